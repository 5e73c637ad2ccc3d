"""Streaming both real arms at once: ``ThreadedExecutor``, one thread per arm.

It is the ``DualArmExecutor`` (``robot_client.cell``) of a cell of DENSO arms; the
simulated cell's world executes trajectories itself. The guard it is given, the cell's
force check, runs before every point of either arm, so that both arms stop within one
controller cycle of a refusal.
"""

from __future__ import annotations

import logging
import threading

import numpy as np

from robot_client.devices import Arm, Guard
from robot_client.motion import DualArmTrajectory
from robot_client.safety import UnsafePlan

log = logging.getLogger(__name__)


class MotionError(RuntimeError):
    """An arm failed while executing a trajectory."""


class _Stopped(Exception):
    """The other arm's stream failed or its guard refused: this one stops too."""


def halt_quietly(arm: Arm) -> None:
    """Halt ``arm``; a failure to halt is logged, not raised (the original failure is the
    one to report)."""
    try:
        arm.halt()
    except Exception as exc:
        log.warning("halting %s failed: %s", arm.name, exc)


class ThreadedExecutor:
    """Streams both real arms at the same time, one thread per arm.

    Each arm's ``stream`` blocks at the controller cycle (slave mode on an RC8), so the two
    threads run side by side. Each calls the guard before each of its points: a guard that
    refuses stops both arms before their next point, and its exception is raised as it is.
    When one arm fails the other is halted, and the failure is raised once both stopped.
    """

    def __init__(self, left: Arm, right: Arm) -> None:
        self.left, self.right = left, right

    def execute(self, traj: DualArmTrajectory, guard: Guard | None = None) -> None:
        for arm in (self.left, self.right):
            if not np.isclose(arm.cycle_s, traj.dt):
                raise UnsafePlan(
                    f"{arm.name} streams at {arm.cycle_s * 1000:.1f} ms, the plan at {traj.dt * 1000:.1f} ms"
                )
        errors: dict[str, BaseException] = {}
        refusals: list[BaseException] = []
        stop = threading.Event()

        def checked() -> None:
            if stop.is_set():
                raise _Stopped()
            if guard is None:
                return
            try:
                guard()
            except BaseException as exc:
                refusals.append(exc)
                stop.set()
                raise

        def run(arm: Arm, positions: np.ndarray, other: Arm) -> None:
            try:
                arm.stream(positions, checked)
            except BaseException as exc:
                errors[arm.name] = exc
                if not stop.is_set():
                    stop.set()
                    halt_quietly(other)

        if len(traj) < 2:
            return
        # The first sample is where the arms are: streaming it again would cost a cycle.
        threads = [
            threading.Thread(target=run, args=(arm, path[1:], other), name=f"stream-{arm.name}")
            for arm, path, other in (
                (self.left, traj.left, self.right),
                (self.right, traj.right, self.left),
            )
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        if refusals:
            raise refusals[0]
        if errors:
            name, exc = next(iter(errors.items()))
            raise MotionError(f"{name} failed while streaming: {exc}") from exc
